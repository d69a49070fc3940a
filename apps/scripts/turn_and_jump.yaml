# Roll a circle and jump while turning (it lands turning); a jump asked for
# during that jump (refused: the robot carries on); a turn the other way and
# a jump; then a backward jump.
# Run: python apps/teleop.py --script apps/scripts/turn_and_jump.yaml
- {at: 0.5, speed: 0.6, yaw_rate: 0.4}
- {at: 3.0, jump: 1.0}
- {at: 3.4, jump: 1.0}
- {at: 6.5, speed: 0.3, yaw_rate: -0.4}
- {at: 8.5, jump: 0.9}
- {at: 12.0, speed: -0.5, yaw_rate: 0.0}
- {at: 14.0, jump: 0.8}
