"""``python -m sorl.cli``: the ``sorl`` command."""

from sorl.cli import main

raise SystemExit(main())
