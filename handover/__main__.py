"""``python -m handover``: the same as the ``handover`` console script."""

from handover.interrupts import main

raise SystemExit(main())
