import os

# Notebooks and long commands honor this for short runs under test.
os.environ.setdefault("WBIL_SHORT_RUN", "1")
