"""Training from bags: the policy (policy), the readers (lamp, stop_sign, landmark, on the
shared loop in readers) and the landmark reader's data (landmark_data)."""
