import os

# No analytics from tests (the Rerun helper checks the exact switch of the pinned version).
os.environ.setdefault("RERUN_ANALYTICS", "0")
