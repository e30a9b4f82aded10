//! springwatch-alarm (grows in its own issue).
