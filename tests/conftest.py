"""Property tests draw reproducible examples unless asked otherwise.

`HYPOTHESIS_PROFILE=search .venv/bin/python -m pytest` draws fresh random examples instead.
"""

import os

from hypothesis import settings

settings.register_profile("reproducible", derandomize=True, deadline=None)
settings.register_profile("search", deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "reproducible"))
