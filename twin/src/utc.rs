//! Dates in UTC from seconds since 1970, for file names and the comments
//! of written files (no time zone database needed).

/// Year, month, day, hour, minute, second of `secs` since 1970-01-01 UTC.
#[must_use]
pub fn civil(secs: u64) -> (i64, u32, u32, u32, u32, u32) {
    let (days, rest) = (secs / 86_400, secs % 86_400);
    // Civil date from days since 1970-01-01 (Howard Hinnant's algorithm).
    let z = i64::try_from(days).unwrap_or(i64::MAX / 2) + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    let rest = u32::try_from(rest).unwrap_or(0);
    (
        y,
        u32::try_from(m).unwrap_or(1),
        u32::try_from(d).unwrap_or(1),
        rest / 3600,
        rest % 3600 / 60,
        rest % 60,
    )
}

/// `YYYYMMDD-HHMMSS`.
#[must_use]
pub fn stamp(secs: u64) -> String {
    let (y, m, d, h, mi, s) = civil(secs);
    format!("{y:04}{m:02}{d:02}-{h:02}{mi:02}{s:02}")
}

/// `YYYY-MM-DD HH:MM:SS UTC`.
#[must_use]
pub fn readable(secs: u64) -> String {
    let (y, m, d, h, mi, s) = civil(secs);
    format!("{y:04}-{m:02}-{d:02} {h:02}:{mi:02}:{s:02} UTC")
}

#[cfg(test)]
mod tests {
    #[test]
    fn dates_match_known_days() {
        assert_eq!(super::stamp(0), "19700101-000000");
        // `date -u -d @1797224400`.
        assert_eq!(super::readable(1_797_224_400), "2026-12-14 05:00:00 UTC");
        // A leap day.
        assert_eq!(super::stamp(951_782_400), "20000229-000000");
    }
}
