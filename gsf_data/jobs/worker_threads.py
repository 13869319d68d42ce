"""One thread for each native thread pool of a process that runs beside others.

gsf runs its work in processes side by side (shard workers, DataLoader workers, Ray tasks), as
many as there are cores. A native pool that starts a thread per core in each of them
oversubscribes the machine, and a pool that spins while it waits for its threads then waits on
every other process: numpy's OpenBLAS turns the (N, 3) @ (3, 3) product of a point transform
from 0.7 ms into 24 ms on this project's 2-core machine when two other processes are busy
(120,000 points; 0.6 ms with its two threads on an idle machine). `single_threaded()` sets
numba's and the BLAS's pools to one thread, through threadpoolctl for the BLAS, whichever
library numpy was built against; torch's pool is the model package's to set. threadpoolctl
limits the BLAS libraries loaded when it is called: numpy's (loaded with numba, imported
first); one a later import brings in (scipy's own) keeps its default.
"""

from __future__ import annotations


def single_threaded() -> None:
    """One thread for numba's parallel kernels and for numpy's BLAS, in this process."""
    # imported here: every gsf-data command imports the jobs package, and numba costs 0.2 s
    import numba
    from threadpoolctl import threadpool_limits

    numba.set_num_threads(1)
    # kept for the process's life: the limiter restores the old limits only when asked
    threadpool_limits(1, user_api="blas")
