import sys

from sim.serve import main

sys.exit(main())
