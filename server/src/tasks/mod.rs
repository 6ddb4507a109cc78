//! Task definitions: checking BDDL files (`noir bddl check`). The 20 NOIR tasks and their goal
//! evaluation on the simulator come with the robot.

pub mod bddl_check;
pub mod tasks_check;
