"""The rules that decide on top of the network: where the car is in its instruction
(progress), when to stop and say why (supervisor), and the rules of the road that cap
the speed or add steering, each giving a Verdict (verdict): the stop sign, the red light,
the vehicle ahead, the lane guard on a turn's exit."""
