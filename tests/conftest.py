import os

# Rerun 0.41 sends no analytics when CI is set (CI sets CI=true); a stray force switch
# must not turn them back on in a test. CI itself is not set here: Hypothesis would
# change profile.
os.environ.pop("FORCE_RERUN_ANALYTICS", None)
