//! Maps: bounds, obstacles and the clearance field (stub, being written).
