"""``python -m rigdata.validate DIR [--full]`` (:mod:`rigdata.validate.cli`)."""
from .cli import main

raise SystemExit(main())
