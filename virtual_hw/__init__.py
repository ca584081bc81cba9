"""The emulated rig: Pinocchio plant, motors, wall and strain gauge, sensors, card, server."""
