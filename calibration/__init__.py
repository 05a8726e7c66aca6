"""Hand-eye calibration of the cameras to the UR arm: ``calibrate-handeye`` (see ``handover.calibrate``)."""
