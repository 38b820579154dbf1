//! Kinematics inside the solve loop allocates nothing: counted by a global allocator.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

use reachpose::{Model, Workspace, effector_jacobians, forward_kinematics};

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::SeqCst);
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn forward_kinematics_and_jacobians_do_not_allocate() {
    let model = Model::default_model();
    let mut ws = Workspace::new(&model);
    let mut q = model.neutral();
    let before = ALLOCATIONS.load(Ordering::SeqCst);
    for k in 0..1000 {
        q[k % 30] = 0.001 * k as f64;
        forward_kinematics(&model, &mut ws, &q);
        effector_jacobians(&model, &mut ws);
    }
    assert_eq!(ALLOCATIONS.load(Ordering::SeqCst), before);
    assert!(ws.effector_position(0).norm() > 0.0);
}
