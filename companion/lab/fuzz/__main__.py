"""``python3 -m companion.lab.fuzz``: the same as ``companion fuzz``."""

import sys

from companion.lab.fuzz.runner import main

sys.exit(main())
