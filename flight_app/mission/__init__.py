"""The mission runtime: camera -> perception -> map -> STMR -> planner -> safety -> vehicle as one
supervised pipeline (``runtime.py``), its composition from the config (``app.py``), the simulated
mission (``sim.py``), the report (``report.py``) and systemd notification (``notify.py``)."""
