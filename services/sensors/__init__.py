"""sensors: LIDAR, IMU, sonar and UWB emulation from ground truth and the world file (docs/sensors.md)."""
