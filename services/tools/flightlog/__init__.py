"""A flight controller's log (a MAVLink ``.tlog`` or an ArduPilot DataFlash ``.bin``) as a
scenario, one job per module:

  timeline   the FC's clock as one monotonic time line (wraps, reboots, corrupt time stamps)
  series     what a log holds (``FlightSeries``), ``LogImportError``, which kind a file is
  tlog       the ``.tlog`` reader
  dataflash  the DataFlash ``.bin`` reader
  scenario   readings to the events of a scenario, and writing them

The command ``pidrone log import`` is ``pidrone.services.tools.log_import``.
"""
