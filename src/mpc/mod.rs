//! The predictive controller: settings, prediction matrices, QP, estimators, `Controller::step`.
