"""Robot model files (``package://wslip_drake/...``).

This directory is the ROS-style package ``wslip_drake`` (see ``package.xml``).
It is installed as the Python package ``wslip_drake.models`` so that
``importlib.resources`` finds it both in a checkout and in an installed wheel.
"""
