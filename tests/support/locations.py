"""Where the tests' files are: the repository and this folder of support modules, scripts
and data (on the tests' ``sys.path`` through pyproject's ``pythonpath``)."""

from pathlib import Path

#: tests/support/: modules the tests import, scripts they start as processes, data/
SUPPORT = Path(__file__).resolve().parent
#: the repository's root
REPO = SUPPORT.parents[1]
