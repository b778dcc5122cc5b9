"""autopilot package of uav-companion."""
