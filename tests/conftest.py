import os

# Rerun must never phone home from a test.
os.environ.setdefault("RERUN", "off")
os.environ.setdefault("RERUN_DISABLE_ANALYTICS", "1")
