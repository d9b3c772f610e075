//! Foot-switch wire protocol: COBS+CRC frames, messages, sans-IO link supervisor (no_std, no alloc)
