"""The project's scenarios, one per module: each a config -> ``make_*_diagram``
-> ``simulate_*`` -> log -> summary (jump, drive, view_robot, roa,
paper_cases, monte_carlo); :mod:`.catalog` lists every diagram by name."""
