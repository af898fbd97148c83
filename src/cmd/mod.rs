pub mod eval;
pub mod register;
pub mod simulate;
