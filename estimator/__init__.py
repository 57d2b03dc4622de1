"""The attitude estimator: the study's extended Kalman filter on decoded CAN frames."""
