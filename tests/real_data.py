"""Where the real flights are: ``$SWINGDAMP_REAL_FLIGHTS`` or ``shared/data/real-flights`` beside
the repository. The project does not ship them (their public repository has no licence); tests
that need them skip with this reason when they are absent."""

import os
from pathlib import Path

import pytest

DATA = Path(os.environ.get("SWINGDAMP_REAL_FLIGHTS",
                           Path(__file__).resolve().parents[2] / "shared" / "data" / "real-flights"))
REASON = (f"the real flights are not in {DATA}: they come from the thesis author's public flight logs "
          f"(not shipped, no licence); put them there or set SWINGDAMP_REAL_FLIGHTS")
needs_real_data = pytest.mark.skipif(not (DATA / "2021-08-20_02_l-2_mp-0.3-wind-0.5.csv").exists(), reason=REASON)
