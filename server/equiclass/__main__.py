import sys

from equiclass.cli import main

sys.exit(main())
