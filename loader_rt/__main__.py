import sys

from loader_rt.cli import main

sys.exit(main())
