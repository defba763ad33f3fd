import sys

from swingdamp.sim.serve import main

sys.exit(main())
