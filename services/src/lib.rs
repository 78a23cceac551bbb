//! The plant, estimator and controller processes and the launcher of the multi-process stack
//! (SPEC §4). They exchange the samples of `slipstream-schemas` through iceoryx2 shared memory;
//! each is a thin loop around the algorithm libraries. Not written yet: the in-process loop of
//! `slipstream-sim` is the oracle they will have to match bit for bit.
