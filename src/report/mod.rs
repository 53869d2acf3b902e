//! The sweep report: measurements ([`metrics`]) and the files a sweep leaves (`report.json`, `report.html`).

pub mod metrics;
