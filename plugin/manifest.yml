# Yak package manifest (Rhino 8 package manager).  Build the package with
#   python plugin/build_yak.py
# which copies this file, the three .py files, the icon and a read-me into a clean folder and runs
# "yak build --platform any" there (or zips the folder when Rhino's Yak tool is not installed); the
# package is written equiclass-<version>-rh8-any.yak (Rhino 8, Windows and Mac) either way.
name: equiclass
version: 0.1.0
authors:
  - equiclass developers
description: >
  The EquiclassDiscretize command for Rhino 8 as Python 3 script files
  (equiclass_discretize.py, its helper equiclass_transport.py and equiclass_launcher.py),
  with an icon and a read-me. The package holds no compiled plug-in (.rhp), so it does
  not register a command by itself: add the alias EquiclassDiscretize once, as
  misc/README.txt says.
  The command sends the selected triangle meshes (Breps and SubDs meshed with their
  render mesh settings) to the local equiclass server
  (Singh & Schaefer 2010, "Triangle Surfaces with Discrete Equivalence Classes") and
  bakes the optimized mesh, a layer per panel class, the flat outlines with their
  quantities, the panel labels and the sheet layouts. It needs the equiclass server
  (a Python package, installed separately), started with: equiclass serve.
# no url: the project has no public page yet (add "url:" with the repository's address before
# pushing the package to a public Yak server; the field is recommended, not required)
icon: icon.png
keywords:
  - panelization
  - mesh
  - triangles
  - fabrication
  - hops
  - architecture
