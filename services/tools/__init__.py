"""The desk tools: what people run at a desk or once on a drone, as against the services that
run on the bus all the time (the rest of :mod:`pidrone.services`).

The ``pidrone`` command line (:mod:`.cli`), the launcher of a whole set-up (``pidrone up``) and
the demo, doctor and watch, the bus inspectors (echo, topic list, hz, log info), calibration,
flight-log import, replays and their reports (scenario, report), and the course's own tools
(classroom template and stencil, credentials for a classroom router, the course wheel). They
may import the services; no service imports them.
"""
