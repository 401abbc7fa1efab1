"""``python -m ans_debit.cli``: the command line."""

import sys

from . import main

sys.exit(main())
