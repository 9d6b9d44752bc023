from dropwatch.cli.main import main

raise SystemExit(main())
