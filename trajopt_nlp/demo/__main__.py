"""``python -m trajopt_nlp.demo``: regenerate the shipped demo excerpt from ../shared/data."""

from trajopt_nlp.demo import main

raise SystemExit(main())
