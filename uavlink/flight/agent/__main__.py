"""``python -m uavlink.flight.agent``: an agent process (see :mod:`uavlink.flight.agent.process`)."""

import sys

from uavlink.flight.agent.process import main

sys.exit(main())
