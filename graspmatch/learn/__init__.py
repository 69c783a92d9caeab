"""learn: success prediction from touch (``haptics``), the factorised grasp sampler
(``sampler``) and von Mises-Fisher distributions on the quaternion sphere (``vmf``)."""
