"""``python -m uavlink.flight.host``: the host process (see :mod:`uavlink.flight.host.process`)."""

import sys

from uavlink.flight.host.process import main

sys.exit(main())
