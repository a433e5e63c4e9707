"""Helpers shared by more than one test folder (``tests/unit``, ``tests/integration``, ...).

* ``waiting``: ``wait_until``, the one polling loop every suite waits with;
* ``ports``: ``free_port``, a loopback TCP port nothing listens on;
* ``processes``: subprocesses with their output in files (``Proc``, ``Processes``), the checks
  on their logs and the ``/proc`` lookups of a process tree;
* ``bus``: a plain Zenoh session on a test's rendezvous (``Bus``) and the samples it collects;
* ``feed``: sensor readings a test publishes on its own clock (``Feed``);
* ``flightlogs``: small flight logs (``.tlog``, DataFlash ``.bin``) with a known motion.

A helper that only one folder uses lives in that folder. Only ``tests`` imports this package.
"""
