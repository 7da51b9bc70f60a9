//! The scripted PushT expert (in progress).
