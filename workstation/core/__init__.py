"""The bottom layer every package may use: published state, anatomy geometry, real-time scheduling, array types."""
