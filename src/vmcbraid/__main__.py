from vmcbraid.cli import main

raise SystemExit(main())
