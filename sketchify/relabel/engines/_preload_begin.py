"""The forkserver's first preload (``forkserver.context``), imported nowhere else.

The garbage collector is off while the forkserver imports the worker's modules and torch
(~10^6 objects: each full collection during the import walks the whole growing heap). Every
two-worker job waits for that import: it took 1.02-1.11 s with the collector on, 0.94-0.98 s
off (2-core Xeon, four runs each). ``_preload_end`` turns it back on.
"""

import gc

gc.disable()
