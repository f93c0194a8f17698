"""``python -m trajopt_nlp``: the same command line as ``trajopt-nlp``."""

from trajopt_nlp.cli import main

raise SystemExit(main())
