//! springwatch-producer (grows in its own issue).
