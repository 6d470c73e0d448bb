//! Civil dates (proleptic Gregorian, UTC) from days and nanoseconds since the Unix epoch, for
//! what must print a date without a clock or a calendar crate: certificates' validity, DICOM
//! dates and times. H. Hinnant, "chrono-Compatible Low-Level Date Algorithms"
//! (`civil_from_days`, `days_from_civil`).

/// A civil date (UTC).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Date {
    /// Year.
    pub year: i32,
    /// Month, 1–12.
    pub month: u8,
    /// Day, 1–31.
    pub day: u8,
}

impl Date {
    /// The date `days` days after 1970-01-01 (`civil_from_days`).
    pub fn from_unix_days(days: i64) -> Date {
        let z = days + 719_468;
        let era = z.div_euclid(146_097);
        let doe = z.rem_euclid(146_097);
        let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
        let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
        let mp = (5 * doy + 2) / 153;
        let day = (doy - (153 * mp + 2) / 5 + 1) as u8;
        let month = if mp < 10 { mp + 3 } else { mp - 9 } as u8;
        let year = (yoe + era * 400 + i64::from(month <= 2)) as i32;
        Date { year, month, day }
    }

    /// Days since 1970-01-01 (`days_from_civil`).
    pub fn unix_days(self) -> i64 {
        let y = i64::from(self.year) - i64::from(self.month <= 2);
        let era = y.div_euclid(400);
        let yoe = y.rem_euclid(400);
        let m = i64::from(self.month);
        let doy = (153 * (if m > 2 { m - 3 } else { m + 9 }) + 2) / 5 + i64::from(self.day) - 1;
        let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
        era * 146_097 + doe - 719_468
    }

    /// The date `days` later (earlier when negative).
    pub fn plus_days(self, days: i64) -> Date {
        Date::from_unix_days(self.unix_days() + days)
    }
}

/// A UTC instant `ns` nanoseconds after the Unix epoch: its date, and the time of day as
/// (hour, minute, second, microsecond).
pub fn utc_from_unix_ns(ns: u64) -> (Date, (u8, u8, u8, u32)) {
    let secs = ns / 1_000_000_000;
    let micros = ((ns % 1_000_000_000) / 1000) as u32;
    let s = secs % 86_400;
    let time = ((s / 3600) as u8, ((s / 60) % 60) as u8, (s % 60) as u8, micros);
    (Date::from_unix_days((secs / 86_400) as i64), time)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn civil_dates_round_trip() {
        let today = Date { year: 2026, month: 12, day: 13 };
        assert_eq!(Date::from_unix_days(0), Date { year: 1970, month: 1, day: 1 });
        assert_eq!(today.unix_days(), 20_800);
        assert_eq!(Date::from_unix_days(20_800), today);
        assert_eq!(Date { year: 2028, month: 2, day: 29 }.plus_days(1), Date { year: 2028, month: 3, day: 1 });
        for d in (-800_000..800_000).step_by(997) {
            assert_eq!(Date::from_unix_days(d).unix_days(), d);
        }
        // 2026-12-22T12:48:46.5Z
        let (date, time) = utc_from_unix_ns(1_797_943_726_500_000_000);
        assert_eq!((date, time), (Date { year: 2026, month: 12, day: 22 }, (12, 48, 46, 500_000)));
    }
}
