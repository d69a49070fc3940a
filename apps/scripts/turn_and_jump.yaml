# Roll a circle and jump while turning (it lands turning), then a jump asked
# for too soon after a speed change (refused: the robot carries on), and a
# backward jump. Run: python apps/teleop.py --script apps/scripts/turn_and_jump.yaml
- {at: 0.5, speed: 0.6, yaw_rate: 0.4}
- {at: 3.0, jump: 1.0}
- {at: 6.5, speed: 0.3, yaw_rate: -0.4}
- {at: 7.0, jump: 0.9}
- {at: 9.0, jump: 0.9}
- {at: 12.0, speed: -0.5, yaw_rate: 0.0}
- {at: 14.0, jump: 0.8}
