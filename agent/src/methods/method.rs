//! Every method the suite trains, named once for the whole workspace: `train --method`, the
//! tables' cells, the records and the QT trainer's own configuration all use this enum and
//! its names.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

/// A training method.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    /// Q-value regularised transformer: critics, η·Q term, candidate RTGs chosen by Q.
    Qt,
    /// Decision Transformer: the same policy, L_DT only, one RTG target.
    Dt,
    /// Behaviour cloning: the transformer without return tokens, L_DT only.
    Bc,
    /// Conservative Q-learning (CORL's).
    Cql,
    /// Q-learning Decision Transformer: CQL, relabelled returns-to-go, then DT.
    Qdt,
    /// TD3 with behaviour cloning (CORL's).
    #[serde(rename = "td3bc")]
    Td3Bc,
    /// Implicit Q-learning (CORL's).
    Iql,
}

impl Method {
    /// Every method, in the order `--help` lists them.
    pub const ALL: [Method; 7] = [
        Method::Qt,
        Method::Dt,
        Method::Bc,
        Method::Cql,
        Method::Qdt,
        Method::Td3Bc,
        Method::Iql,
    ];

    /// The name `train --method`, the records and the logs use.
    pub fn as_str(self) -> &'static str {
        match self {
            Method::Qt => "qt",
            Method::Dt => "dt",
            Method::Bc => "bc",
            Method::Cql => "cql",
            Method::Qdt => "qdt",
            Method::Td3Bc => "td3bc",
            Method::Iql => "iql",
        }
    }

    /// The transformer method that trains the policy, for the methods whose policy is the
    /// conditional transformer (QDT's is DT); `None` for the one-step methods.
    pub fn transformer(self) -> Option<Method> {
        match self {
            Method::Qt => Some(Method::Qt),
            Method::Dt | Method::Qdt => Some(Method::Dt),
            Method::Bc => Some(Method::Bc),
            Method::Cql | Method::Td3Bc | Method::Iql => None,
        }
    }

    /// Whether the method runs through the cached CQL stage that CQL and QDT of one dataset
    /// and seed share.
    pub fn reads_cql_stage(self) -> bool {
        matches!(self, Method::Cql | Method::Qdt)
    }
}

impl fmt::Display for Method {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for Method {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Method::ALL
            .into_iter()
            .find(|m| m.as_str() == s)
            .ok_or_else(|| {
                let known: Vec<&str> = Method::ALL.iter().map(|m| m.as_str()).collect();
                format!("unknown method `{s}`; known: {}", known.join(", "))
            })
    }
}

/// A method compares equal to its name, so records (which store the name) and cells compare
/// directly.
impl PartialEq<str> for Method {
    fn eq(&self, other: &str) -> bool {
        self.as_str() == other
    }
}

impl PartialEq<&str> for Method {
    fn eq(&self, other: &&str) -> bool {
        self.as_str() == *other
    }
}

impl PartialEq<String> for Method {
    fn eq(&self, other: &String) -> bool {
        self.as_str() == other
    }
}

impl PartialEq<Method> for String {
    fn eq(&self, other: &Method) -> bool {
        self == other.as_str()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_name_parses_back_and_serialises_as_itself() {
        for method in Method::ALL {
            assert_eq!(method.as_str().parse::<Method>(), Ok(method));
            assert_eq!(
                serde_json::to_value(method).unwrap(),
                serde_json::json!(method.as_str())
            );
            assert_eq!(method, method.as_str());
        }
        let err = "td3+bc".parse::<Method>().unwrap_err();
        assert!(
            err.contains("unknown method `td3+bc`") && err.contains("td3bc"),
            "{err}"
        );
    }

    #[test]
    fn qdt_trains_a_dt_policy_and_reads_the_cql_stage() {
        assert_eq!(Method::Qdt.transformer(), Some(Method::Dt));
        assert_eq!(Method::Iql.transformer(), None);
        assert!(Method::Qdt.reads_cql_stage() && Method::Cql.reads_cql_stage());
        assert!(!Method::Qt.reads_cql_stage());
    }
}
