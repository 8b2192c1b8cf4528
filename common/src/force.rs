//! The paper's force mapping (its 5.4): the robot's contact force reaches the operator's hand
//! scaled down 35:1 and bounded by the haptic device's limit. The operator station's
//! `[force]` defaults and the robot's paper report both take these values from here.

/// Robot force ÷ this = force in the hand (the paper's 35:1).
pub const HAND_SCALE_DOWN: f64 = 35.0;

/// Hard limit of the force rendered in the hand \[N\] (the paper's 7 N).
pub const HAND_LIMIT_N: f64 = 7.0;
