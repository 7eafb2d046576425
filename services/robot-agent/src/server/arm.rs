//! Ownership of the one arm. The driver lives behind a lock that is only ever tried, never
//! waited for: holding an [`ArmClaim`] is holding the driver, and dropping the claim (job done,
//! planning refused, a task that panicked) gives it back. "Busy" and "the driver is in use" are
//! the same fact, so they cannot disagree.

use std::sync::Arc;

use tokio::sync::{Mutex, OwnedMutexGuard};

use crate::drivers::Driver;

/// The arm's driver and who holds it.
pub(super) struct Arm {
    driver: Arc<Mutex<Box<dyn Driver>>>,
}

/// Exclusive use of the driver until dropped; `Send`, so it can move to the executor thread.
pub(super) struct ArmClaim {
    driver: OwnedMutexGuard<Box<dyn Driver>>,
}

impl Arm {
    pub fn new(driver: Box<dyn Driver>) -> Self {
        Arm { driver: Arc::new(Mutex::new(driver)) }
    }

    /// Takes the arm if nobody holds it; never waits.
    pub fn try_claim(&self) -> Option<ArmClaim> {
        self.driver.clone().try_lock_owned().ok().map(|driver| ArmClaim { driver })
    }
}

impl ArmClaim {
    pub fn driver(&mut self) -> &mut dyn Driver {
        self.driver.as_mut()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::drivers::sim::{SimConfig, SimDriver};

    fn arm() -> Arm {
        Arm::new(Box::new(SimDriver::new(SimConfig::default(), [0.0; 6])))
    }

    #[test]
    fn one_claim_at_a_time_and_dropping_it_frees_the_arm() {
        let arm = arm();
        let first = arm.try_claim().expect("a free arm can be claimed");
        assert!(arm.try_claim().is_none(), "a held arm cannot be claimed twice");
        drop(first);
        assert!(arm.try_claim().is_some(), "dropping the claim gives the arm back");
    }

    #[test]
    fn a_claim_moves_to_another_thread_and_comes_back_when_it_ends() {
        let arm = arm();
        let mut claim = arm.try_claim().unwrap();
        let kind = std::thread::spawn(move || claim.driver().kind()).join().unwrap();
        assert_eq!(kind, crate::drivers::DriverKind::Sim);
        assert!(arm.try_claim().is_some());
    }

    #[test]
    fn a_panicking_holder_still_gives_the_arm_back() {
        let arm = arm();
        let claim = arm.try_claim().unwrap();
        let r = std::thread::spawn(move || {
            let _held = claim;
            panic!("executor bug");
        })
        .join();
        assert!(r.is_err());
        assert!(arm.try_claim().is_some());
    }
}
