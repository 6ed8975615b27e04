//! DEER's parts that need no networks: the change detector (Section 4.1 of the paper), its null
//! calibration and classifier, and the priority rules (Eqs. 15-16) with their ablations.

pub mod calibration;
pub mod classifier;
pub mod detector;
pub mod priority;

pub use priority::Variant;
