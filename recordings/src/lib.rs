//! MCAP recording and replay of the laser bus (to come).
