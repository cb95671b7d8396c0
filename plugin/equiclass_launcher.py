#! python 3
"""Run the newest installed EquiclassDiscretize command: what the EquiclassDiscretize alias runs.

Copy this file once to a folder of your own and point the alias at it:

    _-RunPythonScript "<your folder>/equiclass_launcher.py"

An update of the equiclass package installs the new version into a new folder named after it
(``.../packages/8.0/equiclass/<version>/``) and removes the old one, so an alias pointing into the
package folder would break at every update.  This launcher finds the installed versions at every
run and runs the newest one's ``equiclass_discretize.py``.  ``EQUICLASS_PLUGIN_DIR`` (a folder holding
``equiclass_discretize.py``) runs that one instead, e.g. a checkout of the project.

Rhino 8 CPython 3.9, standard library only.
"""
import os
import re
import runpy
import sys

SCRIPT = "equiclass_discretize.py"
PACKAGE = "equiclass"
PLUGIN_DIR_ENV = "EQUICLASS_PLUGIN_DIR"


def package_roots(environ=None, home=None, platform=None):
    """The folders Rhino 8 installs the equiclass package's versions into (Windows, Mac)."""
    env = os.environ if environ is None else environ
    home = home or os.path.expanduser("~")
    platform = platform or sys.platform
    roots = []
    if platform.startswith("win"):
        appdata = env.get("APPDATA") or os.path.join(home, "AppData", "Roaming")
        roots.append(os.path.join(appdata, "McNeel", "Rhinoceros", "packages", "8.0", PACKAGE))
    else:
        roots.append(os.path.join(home, "Library", "Application Support", "McNeel", "Rhinoceros",
                                  "packages", "8.0", PACKAGE))
    return roots


def version_key(name):
    """Sort key of a version folder's name: "0.10.0" after "0.9.2", a pre-release ("1.0.0-beta")
    before its release, names that are no version first."""
    m = re.match(r"^(\d+(?:\.\d+)*)(.*)$", name)
    if not m:
        return ((), 0, name)
    return (tuple(int(p) for p in m.group(1).split(".")), 0 if m.group(2) else 1, m.group(2))


def newest_script(roots):
    """The ``equiclass_discretize.py`` of the newest version found under ``roots``, or None."""
    found = []
    for root in roots:
        try:
            names = os.listdir(root)
        except OSError:
            continue
        for name in names:
            path = os.path.join(root, name, SCRIPT)
            if os.path.isfile(path):
                found.append((version_key(name), path))
    return max(found)[1] if found else None


def find_script(environ=None, home=None, platform=None):
    """The command script to run: ``EQUICLASS_PLUGIN_DIR``'s, else the newest installed one.
    Raises LookupError saying where it looked."""
    env = os.environ if environ is None else environ
    override = env.get(PLUGIN_DIR_ENV)
    if override:
        path = os.path.join(override, SCRIPT)
        if os.path.isfile(path):
            return path
        raise LookupError("{0} is set to {1}, which holds no {2}".format(PLUGIN_DIR_ENV, override, SCRIPT))
    roots = package_roots(env, home, platform)
    path = newest_script(roots)
    if path is None:
        raise LookupError("no installed equiclass package found (looked in {0}); install it with "
                          "yak install equiclass-<version>-rh8-any.yak".format(", ".join(roots)))
    return path


def main():
    try:
        path = find_script()
    except LookupError as e:
        try:
            import Rhino
            Rhino.RhinoApp.WriteLine("equiclass: {0}".format(e))
        except ImportError:
            print("equiclass: {0}".format(e))
        return None
    return runpy.run_path(path, run_name="__main__")


if __name__ == "__main__":
    main()
