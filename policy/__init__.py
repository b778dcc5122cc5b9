"""policy package of uav-companion."""
