from evaluate.design import STUDY

raise SystemExit(STUDY.main())
