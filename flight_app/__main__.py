"""`python -m flight_app` is the same as the `flight-app` console script."""

import sys

from flight_app.cli import main

sys.exit(main())
