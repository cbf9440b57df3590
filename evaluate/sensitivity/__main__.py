from evaluate.sensitivity import STUDY

raise SystemExit(STUDY.main())
