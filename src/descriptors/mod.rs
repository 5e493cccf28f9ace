//! Point descriptors (paper §7.2): HKS, WKS, curvatures, saliency. (Issue 3.)
