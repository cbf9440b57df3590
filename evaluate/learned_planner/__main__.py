from evaluate.learned_planner import STUDY

raise SystemExit(STUDY.main())
