from cfswarm.cli import main

raise SystemExit(main())
