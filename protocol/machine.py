"""The objects of a node of a multi-axis emulated machine beyond CiA 402 (manufacturer area).

ARM_POSITION_INDEX  0x2F50, INTEGER32, ro, TPDO-mappable: the arm-side angle of this node's
                    joint from an external scale (the gap sensor of Kato et al. 1991), in counts
                    of that scale (``arm_encoder_counts_per_rev`` per arm revolution).
Motor positions are CiA 402's 0x6064 / 0x607A in motor encoder counts.
"""

ARM_POSITION_INDEX = 0x2F50
