import sys

from opencpm.cli import main

sys.exit(main())
