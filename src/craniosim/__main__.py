"""``python -m craniosim``."""

from .cli import main

raise SystemExit(main())
