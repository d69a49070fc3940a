"""wslip_drake: W-SLIP jumping for a wheeled-bipedal robot, on Drake."""

__version__ = "0.1.0"
