import sys

from torchrl_pp.cli.commands import main

sys.exit(main())
