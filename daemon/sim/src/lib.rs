//! Simulated rig: ray-cast scenes lit by any projector slide, with exact ground truth
