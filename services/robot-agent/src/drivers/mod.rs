//! Arm drivers: the trait the motion executor talks to, and its implementations.
