"""Geometry shared by the stages, the policies and the simulator: SE(3), camera models, the hand's
keypoint conventions, rigid fits. No engine code and no task knowledge lives here."""
