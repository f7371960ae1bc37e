//! What `laser router` checks of its accounts before it starts: the
//! dictionary file can be read, no password is a shipped example's
//! (`CHANGE-ME`) or its user's own name, and neither the dictionary nor
//! a password file is readable by other users of the machine.

use std::path::Path;

use anyhow::{Result, bail};

/// The mark of the shipped examples' passwords.
pub(super) const EXAMPLE_MARK: &str = "CHANGE-ME";

/// The accounts of a dictionary whose password anyone could guess: an
/// example's (it contains [`EXAMPLE_MARK`]) or the user's own name.
#[must_use]
pub(super) fn guessable(dictionary: &str) -> Vec<String> {
    dictionary
        .lines()
        .filter_map(|l| l.trim().split_once(':'))
        .map(|(user, password)| (user.trim(), password.trim()))
        .filter(|(user, password)| {
            password.to_ascii_uppercase().contains(EXAMPLE_MARK) || password == user
        })
        .map(|(user, _)| user.to_owned())
        .collect()
}

/// The router's dictionary, checked: refuses a missing one (with what to
/// do) and guessable passwords unless `allow_guessable`; warns when
/// others may read it.
pub(super) fn check_dictionary(file: &Path, allow_guessable: bool) -> Result<()> {
    let text = match std::fs::read_to_string(file) {
        Ok(text) => text,
        Err(e) => bail!(
            "the accounts' dictionary {}: cannot read it ({e}); copy \
             config/zenoh/credentials.example.txt there, give every account a password of its \
             own and chmod 600 it",
            file.display()
        ),
    };
    let weak = guessable(&text);
    if !weak.is_empty() {
        let what = format!(
            "{}: the password of {} is a shipped example's ({EXAMPLE_MARK}) or the user's own \
             name, which anyone who has read the repository can log in with",
            file.display(),
            weak.join(", ")
        );
        if !allow_guessable {
            bail!(
                "{what}; give every account a password of its own (or start with --allow-default-passwords on a bench nobody else reaches)"
            );
        }
        tracing::warn!("{what} (--allow-default-passwords)");
    }
    if let Some(mode) = laser_kit::connect::readable_by_others(file) {
        tracing::warn!(
            "{} (mode {mode}) can be read by other users of this machine: chmod 600 it",
            file.display()
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn examples_and_passwords_that_are_the_user_are_guessable() {
        let dictionary = "twin:twin-CHANGE-ME\nbridge: s3cret-and-long \n\nguest:guest\n\
                          ops:change-me-please\nann:ann2\n";
        assert_eq!(guessable(dictionary), ["twin", "guest", "ops"]);
    }
}
