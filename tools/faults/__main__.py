"""`python -m canbench.tools.faults DOC.md`: rewrite DOC's generated fault kinds section."""

import sys

from canbench.tools.faults.reference import main

raise SystemExit(main(sys.argv[1:]))
