import sys

from handdb.cli import main

sys.exit(main())
