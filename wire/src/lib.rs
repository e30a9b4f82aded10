//! springwatch-wire (grows in its own issue).
