pub mod demo;
pub mod eval;
pub mod poses;
pub mod publish;
pub mod register;
pub mod replay;
pub mod simulate;
pub mod track;
