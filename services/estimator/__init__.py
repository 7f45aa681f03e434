"""estimator: EKF fusing the IMU, UWB (trilateration fix or single ranges), sonar and the scan-matched
pose."""
