from evaluate.test_maps import STUDY

raise SystemExit(STUDY.main())
