//! Calibration solvers: checkerboard detection, camera and projector calibration, radiometric response
