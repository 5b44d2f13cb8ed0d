"""``python -m pneumatic_control.cli`` = ``pneumatic``."""
import sys

from pneumatic_control.cli.main import main

sys.exit(main())
