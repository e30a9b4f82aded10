//! Who may write: users with argon2 password hashes in a file, sessions behind an HttpOnly,
//! SameSite=Strict cookie, and a CSRF token per session that every write must echo in a header.

use std::collections::HashMap;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use argon2::Argon2;
use argon2::password_hash::{PasswordHash, PasswordHasher, PasswordVerifier, SaltString};
use serde::Deserialize;

/// The session cookie's name.
pub const COOKIE: &str = "springwatch_session";
/// The header a write carries the session's CSRF token in.
pub const CSRF_HEADER: &str = "x-csrf-token";

#[derive(Debug, thiserror::Error)]
pub enum UsersError {
    #[error("users file {path}: {detail}")]
    File { path: PathBuf, detail: String },
    #[error("users file {path}: user `{user}`: the password hash is not an argon2 PHC string ({detail})")]
    Hash {
        path: PathBuf,
        user: String,
        detail: String,
    },
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct UsersFile {
    #[serde(default)]
    user: Vec<UserEntry>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct UserEntry {
    name: String,
    /// `$argon2id$v=19$…` (`springwatch hmi-user NAME` makes one).
    password_hash: String,
}

/// The users who may log in.
#[derive(Debug, Default, Clone)]
pub struct Users {
    hashes: HashMap<String, String>,
}

impl Users {
    pub fn load(path: &Path) -> Result<Users, UsersError> {
        let err = |detail: String| UsersError::File {
            path: path.to_path_buf(),
            detail,
        };
        let text = std::fs::read_to_string(path).map_err(|e| err(e.to_string()))?;
        let file: UsersFile = toml::from_str(&text).map_err(|e| err(e.to_string()))?;
        let mut hashes = HashMap::new();
        for u in file.user {
            if u.name.is_empty() || u.name.len() > 32 || u.name.chars().any(char::is_control) {
                return Err(err(format!(
                    "user name `{}`: 1–32 bytes, no control characters",
                    u.name
                )));
            }
            PasswordHash::new(&u.password_hash).map_err(|e| UsersError::Hash {
                path: path.to_path_buf(),
                user: u.name.clone(),
                detail: e.to_string(),
            })?;
            if hashes.insert(u.name.clone(), u.password_hash).is_some() {
                return Err(err(format!("user `{}` appears twice", u.name)));
            }
        }
        Ok(Users { hashes })
    }

    pub fn is_empty(&self) -> bool {
        self.hashes.is_empty()
    }

    /// Whether this user exists and this is the password.
    pub fn verify(&self, user: &str, password: &str) -> bool {
        let Some(hash) = self.hashes.get(user) else {
            // The same work for an unknown user: the answer's time does not tell who exists.
            let _ = hash_password("not a password");
            return false;
        };
        PasswordHash::new(hash).is_ok_and(|h| Argon2::default().verify_password(password.as_bytes(), &h).is_ok())
    }
}

/// An argon2id PHC string of the password, with a random salt.
pub fn hash_password(password: &str) -> Result<String, String> {
    let salt_bytes = random_bytes::<16>().map_err(|e| e.to_string())?;
    let salt = SaltString::encode_b64(&salt_bytes).map_err(|e| e.to_string())?;
    Argon2::default()
        .hash_password(password.as_bytes(), &salt)
        .map(|h| h.to_string())
        .map_err(|e| e.to_string())
}

/// Bytes from the kernel's random source.
pub fn random_bytes<const N: usize>() -> std::io::Result<[u8; N]> {
    let mut b = [0u8; N];
    std::fs::File::open("/dev/urandom")?.read_exact(&mut b)?;
    Ok(b)
}

fn token() -> Option<String> {
    random_bytes::<32>().ok().map(hex_string)
}

fn hex_string(b: [u8; 32]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}

#[derive(Debug, Clone)]
pub struct Session {
    pub user: String,
    pub csrf: String,
    expires: Instant,
}

/// Live sessions by cookie token.
#[derive(Debug)]
pub struct Sessions {
    by_token: HashMap<String, Session>,
    ttl: Duration,
}

impl Sessions {
    pub fn new(ttl: Duration) -> Sessions {
        Sessions {
            by_token: HashMap::new(),
            ttl,
        }
    }

    /// A new session: its cookie token and the session.
    pub fn open(&mut self, user: &str) -> Option<(String, Session)> {
        let now = Instant::now();
        self.by_token.retain(|_, s| s.expires > now);
        let t = token()?;
        let s = Session {
            user: user.to_string(),
            csrf: token()?,
            expires: now + self.ttl,
        };
        self.by_token.insert(t.clone(), s.clone());
        Some((t, s))
    }

    pub fn get(&self, token: &str) -> Option<&Session> {
        self.by_token.get(token).filter(|s| s.expires > Instant::now())
    }

    pub fn close(&mut self, token: &str) {
        self.by_token.remove(token);
    }

    /// The Set-Cookie value for a session: HttpOnly (no script reads it), SameSite=Strict (no
    /// other site's page sends it), the whole site, for the session's lifetime.
    pub fn cookie(&self, token: &str) -> String {
        format!(
            "{COOKIE}={token}; HttpOnly; SameSite=Strict; Path=/; Max-Age={}",
            self.ttl.as_secs()
        )
    }

    /// The Set-Cookie value that ends it.
    pub fn expired_cookie() -> String {
        format!("{COOKIE}=; HttpOnly; SameSite=Strict; Path=/; Max-Age=0")
    }
}

/// The session token in a Cookie header.
pub fn token_in(cookie_header: &str) -> Option<&str> {
    cookie_header
        .split(';')
        .map(str::trim)
        .find_map(|c| c.strip_prefix(COOKIE).and_then(|r| r.strip_prefix('=')))
        .filter(|t| !t.is_empty())
}

/// Constant-time comparison (a CSRF token).
pub fn same(a: &str, b: &str) -> bool {
    a.len() == b.len() && a.bytes().zip(b.bytes()).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// Who may read and act on a page: the users, their sessions, and whether reading needs a
/// login. The screens' HMI and the plant page each hold one.
pub struct Auth {
    pub sessions: std::sync::Mutex<Sessions>,
    pub users: Users,
    pub read_requires_login: bool,
}

impl Auth {
    /// The users file (none: nobody can log in, said in the log), sessions of `session_ttl`.
    pub fn new(users: Option<&Path>, read_requires_login: bool, session_ttl: Duration) -> Result<Auth, UsersError> {
        let users = match users {
            Some(p) => Users::load(p)?,
            None => Users::default(),
        };
        if users.is_empty() {
            tracing::warn!("no users file (or no user in it): nobody can log in, the page is read-only");
        }
        Ok(Auth {
            sessions: std::sync::Mutex::new(Sessions::new(session_ttl)),
            users,
            read_requires_login,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_user_file_of_argon2_hashes_verifies_the_right_password_only() {
        let dir = std::env::temp_dir().join(format!("springwatch-users-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let path = dir.join("users.toml");
        let hash = hash_password("correct horse").expect("hash");
        assert!(hash.starts_with("$argon2id$"), "{hash}");
        std::fs::write(
            &path,
            format!("[[user]]\nname = \"maria\"\npassword_hash = \"{hash}\"\n"),
        )
        .expect("write");
        let users = Users::load(&path).expect("users");
        assert!(users.verify("maria", "correct horse"));
        assert!(!users.verify("maria", "wrong"));
        assert!(!users.verify("olga", "correct horse"));
        std::fs::write(&path, "[[user]]\nname = \"maria\"\npassword_hash = \"plain\"\n").expect("write");
        let e = Users::load(&path).expect_err("not a hash").to_string();
        assert!(e.contains("maria") && e.contains("argon2"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn the_cookie_is_http_only_and_same_site_strict_and_sessions_are_distinct() {
        let mut s = Sessions::new(Duration::from_secs(3600));
        let (t1, s1) = s.open("maria").expect("session");
        let (t2, _) = s.open("maria").expect("session");
        assert_ne!(t1, t2);
        assert_eq!(t1.len(), 64);
        let c = s.cookie(&t1);
        assert!(
            c.contains("HttpOnly") && c.contains("SameSite=Strict") && c.contains("Path=/"),
            "{c}"
        );
        assert_eq!(token_in(&format!("a=b; {COOKIE}={t1}")), Some(t1.as_str()));
        assert_eq!(s.get(&t1).map(|x| x.csrf.clone()), Some(s1.csrf.clone()));
        s.close(&t1);
        assert!(s.get(&t1).is_none());
        assert!(same("abc", "abc") && !same("abc", "abd") && !same("abc", "ab"));
    }
}
