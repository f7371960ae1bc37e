//! Terminal dashboard for the laser twin (to come).
