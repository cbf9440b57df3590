from evaluate.mutation import STUDY

raise SystemExit(STUDY.main())
