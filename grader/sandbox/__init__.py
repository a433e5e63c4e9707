"""The sandbox: a student's code runs here, isolated, bounded in time and memory.

The parent side (``run``, ``isolation``, ``zygote``, ``supervision``, ``scratch``,
``processes``, ``parts``, ``schemas``; ``outcome`` is shared with the checks) starts and watches
a confined child; the child side (``child``, ``confine``, ``zygote_child``, ``tracebacks``,
``harness``, ``traces``, ``handout``) is all the child may read (``confine.CHILD_FILES``). This
file imports nothing: the child imports it before it is confined.
"""
