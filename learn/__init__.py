# A `python -m` command of this package starts again with glibc's huge pages (learn/host.py); imports do not.
from learn.host import restart_with_hugepages

restart_with_hugepages()
