from evaluate.queries import STUDY

raise SystemExit(STUDY.main())
