import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from hypothesis import settings  # noqa: E402

# These machines are noisy, and some properties call numba kernels whose first call loads the
# compiled code: per-example deadlines would make such tests flaky without finding anything.
settings.register_profile("swingdamp", deadline=None)
settings.load_profile("swingdamp")
