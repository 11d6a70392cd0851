"""TS 38.211 definitions shared by the receiver and the emulated UEs (SRS, low-PAPR sequences, OFDM)."""
