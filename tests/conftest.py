"""Set-up shared by every test module."""

import sys

# pytest rewrites the asserts of every test module when it imports it and keeps the result
# in __pycache__, unless bytecode writing is off (PYTHONDONTWRITEBYTECODE=1, as on our CI
# machines): then every run, and every xdist worker, rewrites all of them again. Measured on
# the 2-core VM: collection 11.7 s of CPU without the cache, 4.7 s with it, per worker.
sys.dont_write_bytecode = False
