"""The controller and the simulator (or a robot) as two processes over LCM.

- :mod:`.config`: :class:`~.config.LcmConfig` (URL, channels, timing mode,
  watchdog), ``JumpConfig.lcm``.
- :mod:`.messages`: the devices' samples and the commands as the shipped LCM
  types (:mod:`wslip_drake.lcmtypes`), checked on the way in.
- :mod:`.sim_process`: the station and the devices; publishes their samples
  at 1 kHz, applies the newest torque command, its watchdog.
- :mod:`.controller_process`: the estimator, planners, switcher and
  controllers on those samples; publishes the commands at 500 Hz.
- :mod:`.hub`: the loopback ``tcpq://`` hub the two meet through on one machine.
- :mod:`.launch`: a jump run as hub + controller + simulator processes.
"""
