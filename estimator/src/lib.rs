//! springwatch-estimator (grows in its own issue).
