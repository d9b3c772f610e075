//! Foot-switch host driver over serial, modem-line mode, and the simulated pedal firmware on a pty
