"""``python -m wecjax.cli``: the ``wecjax`` command."""

import sys

from . import main

sys.exit(main())
