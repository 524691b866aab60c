import sys

from torchrl_pp.cli import main

sys.exit(main())
