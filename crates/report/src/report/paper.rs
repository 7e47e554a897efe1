//! The seed paper's numbers (data/published/exp_mech_2014.csv).

use serde::{Deserialize, Serialize};
use std::path::Path;

use super::ReportError;

/// One number the paper reports.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PublishedRow {
    /// Quantity, e.g. `wave_speed_measured`.
    pub quantity: String,
    /// Configuration, e.g. `ptfe_chain` or `ptfe-ptfe`.
    pub configuration: String,
    /// Value in SI units.
    pub value: f64,
    /// Unit as written.
    pub unit: String,
    /// Where in the paper.
    pub source: String,
}

/// Reads the published numbers; every refusal names the file and the line.
pub fn published_rows(path: &Path) -> Result<Vec<PublishedRow>, ReportError> {
    let err = |message: String| ReportError::Read {
        path: path.to_path_buf(),
        message,
    };
    let mut reader = csv::Reader::from_path(path).map_err(|e| err(e.to_string()))?;
    let mut rows = Vec::new();
    for (i, r) in reader.deserialize::<PublishedRow>().enumerate() {
        let row = r.map_err(|e| err(format!("line {}: {e}", i + 2)))?;
        if !row.value.is_finite() {
            return Err(err(format!(
                "line {}: value {} is not finite",
                i + 2,
                row.value
            )));
        }
        rows.push(row);
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_file_parses_and_holds_the_headline_numbers() {
        let p =
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../../data/published/exp_mech_2014.csv");
        let rows = published_rows(&p).unwrap();
        let get = |q: &str, c: &str| {
            rows.iter()
                .find(|r| r.quantity == q && r.configuration == c)
                .map(|r| r.value)
        };
        assert_eq!(get("youngs_modulus_fitted", "ptfe"), Some(856.4e6));
        assert_eq!(get("alpha", "ptfe-ptfe"), Some(0.30));
        assert_eq!(get("wave_speed_measured", "steel_chain"), Some(727.0));
    }

    #[test]
    fn a_bad_value_names_the_line() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("p.csv");
        std::fs::write(
            &p,
            "quantity,configuration,value,unit,source\na,b,1.0,m,x\nc,d,oops,m,y\n",
        )
        .unwrap();
        let e = published_rows(&p).unwrap_err().to_string();
        assert!(e.contains("line 3") && e.contains("p.csv"), "{e}");
    }
}
