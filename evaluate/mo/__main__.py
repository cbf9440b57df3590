from evaluate.mo import STUDY

raise SystemExit(STUDY.main())
