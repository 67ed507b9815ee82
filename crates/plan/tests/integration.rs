//! The integration tests of `mts3-plan` as one binary (`cargo test -p mts3-plan --test
//! integration`).

mod lqr;
mod reference;
