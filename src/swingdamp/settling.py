"""The settling bands every step figure is read against (DESIGN.md section 8), in one place: the
step figures (:mod:`swingdamp.report.metrics`) and the physical limit they are compared with
(:mod:`swingdamp.control.physical_limit`) both read them here."""

import math

VELOCITY_BAND = 0.02  # velocity settling band, a fraction of the step |dv|
SWING_BAND_RAD = math.radians(1.0)  # swing settling band (rad): 1 degree
