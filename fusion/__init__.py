"""GTSAM iSAM2 fusion of PureACL priors, odometry and GPS."""
