"""``python -m flypend.harness`` runs the CLI."""

import sys

from flypend.harness.cli import main

sys.exit(main())
