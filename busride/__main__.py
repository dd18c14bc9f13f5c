from busride.cli import main

raise SystemExit(main())
