"""The forkserver's last preload (``forkserver.context``), imported nowhere else.

``gc.freeze()``, then the collector back on. The forkserver holds torch and the readers, ~10^6
objects. A worker forked from it runs a full collection soon after it starts, which writes to
every object's header and so copies every page of that heap: 0.1 s of CPU and ~45 MB per
worker (measured: 11,600 page faults before its initializer ran; 1,600 frozen). Frozen, those
objects are left out of every collection, in the forkserver and in its workers.
"""

import gc

gc.freeze()
gc.enable()
