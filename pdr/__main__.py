import sys

from pdr.cli.main import main

sys.exit(main())
