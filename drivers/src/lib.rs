//! marus-drivers: the devices of the system behind role traits (robot, ultrasound, RGB-D camera, markers).
