//! Ink rendering: a canvas-sized bitmap that the pen marks wherever its tip is pressed.
