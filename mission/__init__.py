"""mission package of uav-companion."""
