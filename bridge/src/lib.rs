//! Bridge between real gimbal telemetry and the twin (to come).
