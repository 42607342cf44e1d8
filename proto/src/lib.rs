//! gracenav wire protocol.
