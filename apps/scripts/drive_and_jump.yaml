# Drive up to 0.5 m/s, jump to 1.0 m, speed up to 0.8 m/s, jump to 0.9 m,
# back off to rest. Run: python apps/teleop.py --script apps/scripts/drive_and_jump.yaml
- {at: 0.5, speed: 0.5}
- {at: 2.5, jump: 1.0}
- {at: 6.0, speed: 0.8}
- {at: 8.0, jump: 0.9}
- {at: 11.0, speed: 0.0}
