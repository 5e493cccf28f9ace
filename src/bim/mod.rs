//! Blended Intrinsic Maps (Kim, Lipman, Funkhouser, SIGGRAPH 2011): the continuous initial map
//! T0 when the user has none. (Issue 7.)
