from evaluate.reproduction import STUDY

raise SystemExit(STUDY.main())
