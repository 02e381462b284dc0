"""The monocular experiment: depth from disparity, supervision sets from pseudo-labels, Eigen metrics."""
