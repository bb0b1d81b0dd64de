"""``python -m flypend.harness`` runs the CLI."""

import sys

from flypend.harness.cli.main import main

sys.exit(main())
