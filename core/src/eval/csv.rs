//! `results.csv`: one row per (experiment, controller), for spreadsheets and pandas.
//!
//! Labels are free text (`MN-MD3+BC, literal recipe`, a `csv:` path), so a field that holds a
//! comma, a quote or a line break is quoted as RFC 4180 says; a plain `split(',')` of such a row
//! used to shift every column after it.

use std::fmt::Write;

use super::ExperimentResult;

/// The header of [`results_csv`].
pub const RESULTS_CSV_HEADER: &str = "experiment,arm,controller,runs,mean_error,mean_error_ci95,variance,variance_ci95,convergence_steps,convergence_ci95,err_u,err_v,err_depth,final_mae,feature_losses";

/// A CSV field: as it is, or in double quotes (inner quotes doubled) where it needs them.
pub fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// Every controller of every result, one row each, under [`RESULTS_CSV_HEADER`].
pub fn results_csv(results: &[ExperimentResult]) -> String {
    let mut csv = format!("{RESULTS_CSV_HEADER}\n");
    for r in results {
        for c in &r.controllers {
            let _ = writeln!(
                csv,
                "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
                csv_field(&r.experiment),
                csv_field(&r.arm),
                csv_field(&c.controller),
                c.runs,
                c.mean_error.mean,
                c.mean_error.ci95,
                c.error_variance.mean,
                c.error_variance.ci95,
                c.convergence_steps.mean,
                c.convergence_steps.ci95,
                c.component_error[0].mean,
                c.component_error[1].mean,
                c.component_error[2].mean,
                c.final_mae.mean,
                c.feature_losses
            );
        }
    }
    csv
}

#[cfg(test)]
mod tests {
    use super::*;

    /// RFC 4180's reading of one line: fields split at commas outside quotes, `""` inside
    /// quotes a quote.
    fn read_line(line: &str) -> Vec<String> {
        let (mut fields, mut cur, mut quoted) = (Vec::new(), String::new(), false);
        let mut chars = line.chars().peekable();
        while let Some(ch) = chars.next() {
            match (ch, quoted) {
                ('"', true) if chars.peek() == Some(&'"') => {
                    cur.push('"');
                    chars.next();
                }
                ('"', _) => quoted = !quoted,
                (',', false) => fields.push(std::mem::take(&mut cur)),
                _ => cur.push(ch),
            }
        }
        fields.push(cur);
        fields
    }

    #[test]
    fn labels_with_commas_and_quotes_keep_their_columns() {
        assert_eq!(RESULTS_CSV_HEADER.split(',').count(), 15);
        for s in [
            "MN-MD3+BC",
            "MN-MD3+BC, literal recipe",
            "csv:a \"b\", c.csv",
        ] {
            assert_eq!(read_line(&csv_field(s)), [s]);
        }
        let row = format!(
            "{},puma560,{},3",
            csv_field("spiral (literal recipe)"),
            csv_field("MN-MD3+BC, literal recipe")
        );
        let fields = read_line(&row);
        assert_eq!(fields[2], "MN-MD3+BC, literal recipe");
        assert_eq!(fields.len(), 4);
    }
}
