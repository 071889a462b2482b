"""The hierarchies of the small public rigs the rig tests read (sources and licences in
``tests/data/rigs/LICENSES.md``), and the motion the tests give them.

Only each file's HIERARCHY section is kept (its joints, offsets, channels and end sites) with its
frame time, frame count and first root position; :func:`write_rigs` writes each as a BVH file whose
frames turn every rotation channel along its own smooth curve, so no motion of the sources is
stored in the project.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Dict, List

#: file name -> its HIERARCHY text, frame time (s), frame count and first root position
RIGS: Dict[str, dict] = {
    'biovision_example.bvh': dict(
        frame_time=0.033333, frames=2, root_position=[8.03, 35.01, 88.36],
        hierarchy="""\
HIERARCHY

ROOT Hips
{
	OFFSET	0.00	0.00	0.00
	CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation

	JOINT Chest
	{
		OFFSET	 0.00	 5.21	 0.00
		CHANNELS 3 Zrotation Xrotation Yrotation
		JOINT Neck
		{
			OFFSET	 0.00	 18.65	 0.00
			CHANNELS 3 Zrotation Xrotation Yrotation
			JOINT Head
			{
				OFFSET	 0.00	 5.45	 0.00
				CHANNELS 3 Zrotation Xrotation Yrotation
				End Site
				{
					OFFSET	 0.00	 3.87	 0.00
				}
			}
		}
		JOINT LeftCollar
		{
			OFFSET	 1.12	 16.23	 1.87

			CHANNELS 3 Zrotation Xrotation Yrotation
			JOINT LeftUpArm
			{
				OFFSET	 5.54	 0.00	 0.00
				CHANNELS 3 Zrotation Xrotation Yrotation
				JOINT LeftLowArm
				{
					OFFSET	 0.00	-11.96	 0.00
					CHANNELS 3 Zrotation Xrotation Yrotation
					JOINT LeftHand
					{
						OFFSET	 0.00	-9.93	 0.00
						CHANNELS 3 Zrotation Xrotation Yrotation
						End Site
						{
							OFFSET	 0.00	-7.00	 0.00
						}
					}
				}
			}
		}
		JOINT RightCollar
		{
			OFFSET	-1.12	 16.23	 1.87
			CHANNELS 3 Zrotation Xrotation Yrotation
			JOINT RightUpArm
			{
				OFFSET	-6.07	 0.00	 0.00
				CHANNELS 3 Zrotation Xrotation Yrotation
				JOINT RightLowArm
				{
					OFFSET	 0.00	-11.82	 0.00
					CHANNELS 3 Zrotation Xrotation Yrotation
					JOINT RightHand
					{
						OFFSET	 0.00	-10.65	 0.00
						CHANNELS 3 Zrotation Xrotation Yrotation
						End Site
						{
							OFFSET	 0.00	-7.00	 0.00
						}
					}
				}
			}
		}
	}

	JOINT LeftUpLeg
	{
		OFFSET	 3.91	 0.00	 0.00
		CHANNELS 3 Zrotation Xrotation Yrotation
		JOINT LeftLowLeg
		{
			OFFSET	 0.00	-18.34	 0.00
			CHANNELS 3 Zrotation Xrotation Yrotation
			JOINT LeftFoot
			{
				OFFSET	 0.00	-17.37	 0.00
				CHANNELS 3 Zrotation Xrotation Yrotation
				End Site
				{
					OFFSET	 0.00	-3.46	 0.00
				}

			}
		}
	}
	JOINT RightUpLeg
	{
		OFFSET	-3.91	 0.00	 0.00
		CHANNELS 3 Zrotation Xrotation Yrotation
		JOINT RightLowLeg
		{

			OFFSET	 0.00	-17.63	 0.00
			CHANNELS 3 Zrotation Xrotation Yrotation
			JOINT RightFoot
			{
				OFFSET	 0.00	-17.14	 0.00
				CHANNELS 3 Zrotation Xrotation Yrotation

				End Site
				{
					OFFSET	 0.00	-3.75	 0.00
				}
			}
		}
	}
}
"""),
    'boxing_toes.bvh': dict(
        frame_time=0.01, frames=11, root_position=[-6.101614, 91.753342, 50.165031],
        hierarchy="""\
HIERARCHY
ROOT Hips
{
    OFFSET 0.000000 0.000000 0.000000
    CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
    JOINT Ab
    {
        OFFSET -0.000000 8.268300 -0.000000
        CHANNELS 3 Zrotation Xrotation Yrotation
        JOINT Chest
        {
            OFFSET -0.000000 22.417377 -0.000000
            CHANNELS 3 Zrotation Xrotation Yrotation
            JOINT Neck
            {
                OFFSET -0.000000 22.417377 0.000000
                CHANNELS 3 Zrotation Xrotation Yrotation
                JOINT Head
                {
                    OFFSET -0.000000 11.000000 0.000000
                    CHANNELS 3 Zrotation Xrotation Yrotation
                    End Site
                    {
                        OFFSET -0.000000 17.000000 0.000000
                    }
                }
            }
            JOINT LeftCollar
            {
                OFFSET -0.000000 22.417377 0.000000
                CHANNELS 3 Zrotation Xrotation Yrotation
                JOINT LeftShoulder
                {
                    OFFSET 20.000000 -0.000000 0.000000
                    CHANNELS 3 Zrotation Xrotation Yrotation
                    JOINT LeftElbow
                    {
                        OFFSET 25.590265 0.000000 0.000000
                        CHANNELS 3 Zrotation Xrotation Yrotation
                        JOINT LeftWrist
                        {
                            OFFSET 23.451790 0.000000 0.000000
                            CHANNELS 3 Zrotation Xrotation Yrotation
                            End Site
                            {
                                OFFSET 15.000001 0.000000 0.000000
                            }
                        }
                    }
                }
            }
            JOINT RightCollar
            {
                OFFSET -0.000000 22.417377 0.000000
                CHANNELS 3 Zrotation Xrotation Yrotation
                JOINT RightShoulder
                {
                    OFFSET -20.000000 0.000000 0.000000
                    CHANNELS 3 Zrotation Xrotation Yrotation
                    JOINT RightElbow
                    {
                        OFFSET -25.590265 0.000000 0.000000
                        CHANNELS 3 Zrotation Xrotation Yrotation
                        JOINT RightWrist
                        {
                            OFFSET -23.451790 0.000000 0.000000
                            CHANNELS 3 Zrotation Xrotation Yrotation
                            End Site
                            {
                                OFFSET -15.000001 0.000000 0.000000
                            }
                        }
                    }
                }
            }
        }
    }
    JOINT LeftHip
    {
        OFFSET 12.000000 0.000000 0.000000
        CHANNELS 3 Zrotation Xrotation Yrotation
        JOINT LeftKnee
        {
            OFFSET -0.000000 -42.224018 0.000000
            CHANNELS 3 Zrotation Xrotation Yrotation
            JOINT LeftAnkle
            {
                OFFSET -0.000000 -43.430279 0.000000
                CHANNELS 3 Zrotation Xrotation Yrotation
                JOINT LeftToes
                {
                    OFFSET -0.000000 -6.500000 15.000001
                    CHANNELS 3 Zrotation Xrotation Yrotation
                    End Site
                    {
                        OFFSET -0.000000 0.000000 10.000000
                    }
                }
            }
        }
    }
    JOINT RightHip
    {
        OFFSET -12.000000 0.000000 0.000000
        CHANNELS 3 Zrotation Xrotation Yrotation
        JOINT RightKnee
        {
            OFFSET -0.000000 -42.224018 0.000000
            CHANNELS 3 Zrotation Xrotation Yrotation
            JOINT RightAnkle
            {
                OFFSET -0.000000 -43.430279 0.000000
                CHANNELS 3 Zrotation Xrotation Yrotation
                JOINT RightToes
                {
                    OFFSET -0.000000 -6.500000 15.000001
                    CHANNELS 3 Zrotation Xrotation Yrotation
                    End Site
                    {
                        OFFSET -0.000000 0.000000 10.000000
                    }
                }
            }
        }
    }
}
"""),
    'mocapbank.bvh': dict(
        frame_time=0.033333, frames=16, root_position=[-44.0003, 93.5663, 229.0256],
        hierarchy="""\
HIERARCHY
ROOT Hips
{
  OFFSET 0.0000 0.0000 0.0000
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Chest
  {
    OFFSET -0.1728 10.2870 0.1254
    CHANNELS 3 Zrotation Xrotation Yrotation
    JOINT Chest2
    {
      OFFSET 0.3229 15.8173 -2.6440
      CHANNELS 3 Zrotation Xrotation Yrotation
      JOINT LeftCollar
      {
        OFFSET -0.0683 16.8828 0.2989
        CHANNELS 3 Zrotation Xrotation Yrotation
        JOINT LeftShoulder
        {
          OFFSET 16.0110 -3.0750 2.0528
          CHANNELS 3 Zrotation Xrotation Yrotation
          JOINT LeftElbow
          {
            OFFSET 2.6153 -25.4187 1.7231
            CHANNELS 3 Zrotation Xrotation Yrotation
            JOINT LeftWrist
            {
              OFFSET 2.3595 -22.4741 1.0488
              CHANNELS 3 Zrotation Xrotation Yrotation
              End Site
              {
                  OFFSET 1.4871 -13.9919 1.1523
              }
            }
          }
        }
      }
      JOINT RightCollar
      {
        OFFSET -0.0683 16.8828 0.2989
        CHANNELS 3 Zrotation Xrotation Yrotation
        JOINT RightShoulder
        {
          OFFSET -16.3743 -2.4390 2.0841
          CHANNELS 3 Zrotation Xrotation Yrotation
          JOINT RightElbow
          {
            OFFSET -2.6865 -25.0857 1.2959
            CHANNELS 3 Zrotation Xrotation Yrotation
            JOINT RightWrist
            {
              OFFSET -2.3810 -22.8348 1.0329
              CHANNELS 3 Zrotation Xrotation Yrotation
              End Site
              {
                  OFFSET -1.4652 -14.7234 1.0705
              }
            }
          }
        }
      }
      JOINT Neck
      {
        OFFSET -0.0683 16.8828 0.2989
        CHANNELS 3 Zrotation Xrotation Yrotation
        JOINT Head
        {
          OFFSET 0.1300 11.4121 4.7143
          CHANNELS 3 Zrotation Xrotation Yrotation
          End Site
          {
              OFFSET 0.0452 18.0438 0.3379
          }
        }
      }
    }
  }
  JOINT LeftHip
  {
    OFFSET 9.3186 -0.0408 3.5432
    CHANNELS 3 Zrotation Xrotation Yrotation
    JOINT LeftKnee
    {
      OFFSET -0.5435 -48.8357 0.3144
      CHANNELS 3 Zrotation Xrotation Yrotation
      JOINT LeftAnkle
      {
        OFFSET 0.2027 -38.4920 -4.2946
        CHANNELS 3 Zrotation Xrotation Yrotation
        End Site
        {
            OFFSET 1.1879 -7.4484 17.8063
        }
      }
    }
  }
  JOINT RightHip
  {
    OFFSET -10.0712 -0.0749 3.1483
    CHANNELS 3 Zrotation Xrotation Yrotation
    JOINT RightKnee
    {
      OFFSET 0.3157 -48.5179 0.1055
      CHANNELS 3 Zrotation Xrotation Yrotation
      JOINT RightAnkle
      {
        OFFSET -1.1248 -38.4399 -3.4305
        CHANNELS 3 Zrotation Xrotation Yrotation
        End Site
        {
            OFFSET -1.3336 -7.3741 17.3830
        }
      }
    }
  }
}
"""),
    'momask_template.bvh': dict(
        frame_time=0.016667, frames=9, root_position=[-0.159536, 1.582612, 0.03013],
        hierarchy="""\
HIERARCHY
ROOT Hips
{
	OFFSET -0.001795 -0.223333 0.028219
	CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation 
	JOINT LeftUpLeg
	{
		OFFSET 0.069520 -0.091406 -0.006815
		CHANNELS 3 Zrotation Yrotation Xrotation
		JOINT LeftLeg
		{
			OFFSET 0.034277 -0.375199 -0.004496
			CHANNELS 3 Zrotation Yrotation Xrotation
			JOINT LeftFoot
			{
				OFFSET -0.013596 -0.397961 -0.043693
				CHANNELS 3 Zrotation Yrotation Xrotation
				JOINT LeftToe
				{
					OFFSET 0.026358 -0.055791 0.119288
					CHANNELS 3 Zrotation Yrotation Xrotation
					End Site
					{
						OFFSET 0.000000 0.000000 0.000000
					}
				}
			}
		}
	}
	JOINT RightUpLeg
	{
		OFFSET -0.067670 -0.090522 -0.004320
		CHANNELS 3 Zrotation Yrotation Xrotation
		JOINT RightLeg
		{
			OFFSET -0.038290 -0.382569 -0.008850
			CHANNELS 3 Zrotation Yrotation Xrotation
			JOINT RightFoot
			{
				OFFSET 0.015774 -0.398415 -0.042312
				CHANNELS 3 Zrotation Yrotation Xrotation
				JOINT RightToe
				{
					OFFSET -0.025372 -0.048144 0.123348
					CHANNELS 3 Zrotation Yrotation Xrotation
					End Site
					{
						OFFSET 0.000000 0.000000 0.000000
					}
				}
			}
		}
	}
	JOINT Spine
	{
		OFFSET -0.002533 0.108963 -0.026696
		CHANNELS 3 Zrotation Yrotation Xrotation
		JOINT Spine1
		{
			OFFSET 0.005487 0.135180 0.001092
			CHANNELS 3 Zrotation Yrotation Xrotation
			JOINT Spine2
			{
				OFFSET 0.001457 0.052922 0.025425
				CHANNELS 3 Zrotation Yrotation Xrotation
				JOINT Neck
				{
					OFFSET -0.002778 0.213870 -0.042857
					CHANNELS 3 Zrotation Yrotation Xrotation
					JOINT Head
					{
						OFFSET 0.005152 0.064970 0.051349
						CHANNELS 3 Zrotation Yrotation Xrotation
						End Site
						{
							OFFSET 0.000000 0.000000 0.000000
						}
					}
				}
				JOINT LeftShoulder
				{
					OFFSET 0.078845 0.121749 -0.034090
					CHANNELS 3 Zrotation Yrotation Xrotation
					JOINT LeftArm
					{
						OFFSET 0.090977 0.030469 -0.008868
						CHANNELS 3 Zrotation Yrotation Xrotation
						JOINT LeftForeArm
						{
							OFFSET 0.259612 -0.012772 -0.027456
							CHANNELS 3 Zrotation Yrotation Xrotation
							JOINT LeftHand
							{
								OFFSET 0.249234 0.008986 -0.001171
								CHANNELS 3 Zrotation Yrotation Xrotation
								End Site
								{
									OFFSET 0.000000 0.000000 0.000000
								}
							}
						}
					}
				}
				JOINT RightShoulder
				{
					OFFSET -0.081759 0.118833 -0.038615
					CHANNELS 3 Zrotation Yrotation Xrotation
					JOINT RightArm
					{
						OFFSET -0.096012 0.032551 -0.009143
						CHANNELS 3 Zrotation Yrotation Xrotation
						JOINT RightForeArm
						{
							OFFSET -0.253742 -0.013329 -0.021401
							CHANNELS 3 Zrotation Yrotation Xrotation
							JOINT RightHand
							{
								OFFSET -0.255298 0.007772 -0.005559
								CHANNELS 3 Zrotation Yrotation Xrotation
								End Site
								{
									OFFSET 0.000000 0.000000 0.000000
								}
							}
						}
					}
				}
			}
		}
	}
}
"""),
    'pirouette.bvh': dict(
        frame_time=0.00833333, frames=5, root_position=[],
        hierarchy="""\
HIERARCHY
ROOT hip
{
OFFSET 0 0 0
CHANNELS 3 Zrotation Yrotation Xrotation 
JOINT abdomen
{
	OFFSET 0 20.6881 -0.73152
	CHANNELS 3 Zrotation Yrotation Xrotation 
	JOINT chest
	{
		OFFSET 0 11.7043 -0.48768
		CHANNELS 3 Zrotation Yrotation Xrotation 
		JOINT neck
		{
			OFFSET 0 22.1894 -2.19456
			CHANNELS 3 Zrotation Yrotation Xrotation 
			End Site
			{
				OFFSET 0 10 0
			}
		}
		JOINT rcollar
		{
			OFFSET -2.68224 19.2634 -4.8768
			CHANNELS 3 Zrotation Yrotation Xrotation 
			JOINT rshldr
			{
				OFFSET -8.77824 -1.95073 1.46304
				CHANNELS 3 Zrotation Yrotation Xrotation 
				JOINT rforearm
				{
					OFFSET -28.1742 -1.7115 0.48768
					CHANNELS 3 Zrotation Yrotation Xrotation 
					JOINT rhand
					{
						OFFSET -22.5879 0.773209 7.07136
						CHANNELS 3 Zrotation Yrotation Xrotation 
						End Site
						{
							OFFSET -11.24714 1.18213 3.41376
						}
					}
				}
			}
		}
		JOINT lcollar
		{
			OFFSET 2.68224 19.2634 -4.8768
			CHANNELS 3 Zrotation Yrotation Xrotation 
			JOINT lshldr
			{
				OFFSET 8.77824 -1.95073 1.46304
				CHANNELS 3 Zrotation Yrotation Xrotation 
				JOINT lforearm
				{
					OFFSET 28.1742 -1.7115 0.48768
					CHANNELS 3 Zrotation Yrotation Xrotation 
					JOINT lhand
					{
						OFFSET 22.5879 0.773209 7.07136
						CHANNELS 3 Zrotation Yrotation Xrotation 
						End Site
						{
							OFFSET 11.24714 1.18213 3.41376
						}
					}
				}
			}
		}
	}
}
JOINT rbuttock
{
	OFFSET -8.77824 4.35084 1.2192
	CHANNELS 3 Zrotation Yrotation Xrotation 
	JOINT rthigh
	{
		OFFSET 0 -1.70687 -2.19456
		CHANNELS 3 Zrotation Yrotation Xrotation 
		JOINT rshin
		{
			OFFSET 0 -36.8199 0.73152
			CHANNELS 3 Zrotation Yrotation Xrotation 
			JOINT rfoot
			{
				OFFSET 0.73152 -45.1104 -5.12064
				CHANNELS 3 Zrotation Yrotation Xrotation 
				End Site
				{
					OFFSET -1.1221 -3.69964 12.103
				}
			}
		}
	}
}
JOINT lbuttock
{
	OFFSET 8.77824 4.35084 1.2192
	CHANNELS 3 Zrotation Yrotation Xrotation 
	JOINT lthigh
	{
		OFFSET 0 -1.70687 -2.19456
		CHANNELS 3 Zrotation Yrotation Xrotation 
		JOINT lshin
		{
			OFFSET 0 -36.8199 0.73152
			CHANNELS 3 Zrotation Yrotation Xrotation 
			JOINT lfoot
			{
				OFFSET -0.73152 -45.1104 -5.12064
				CHANNELS 3 Zrotation Yrotation Xrotation 
				End Site
				{
					OFFSET 1.1221 -3.69964 12.103
				}
			}
		}
	}
}
}
"""),
}


def _channel_counts(hierarchy: str) -> List[int]:
    return [int(line.split()[1]) for line in hierarchy.splitlines() if line.strip().startswith("CHANNELS")]


def motion_text(name: str) -> str:
    """The BVH text of rig ``name``: its hierarchy and frames in which the root keeps its first
    position, drifting forward a little, and every rotation channel follows its own sine of
    up to 12 degrees (poses a person can take, different at every frame)."""
    rig = RIGS[name]
    h = rig["hierarchy"]
    lines = [l.split() for l in h.splitlines() if l.strip().startswith("CHANNELS")]
    rows = []
    for f in range(rig["frames"]):
        vals: List[float] = []
        c = 0
        for j, parts in enumerate(lines):
            pos = iter(rig["root_position"]) if j == 0 else iter(())
            for ch in parts[2:]:
                if ch.endswith("position"):
                    v = next(pos, 0.0)
                    vals.append(v + (0.002 * f * abs(v) if ch.startswith("Z") else 0.0))
                else:
                    vals.append(12.0 * math.sin(0.35 * f + 1.7 * c + 0.3 * j) * (0.5 + 0.5 * math.cos(c)))
                c += 1
        rows.append(" ".join(f"{v:.6f}" for v in vals))
    return h + f"MOTION\nFrames: {rig['frames']}\nFrame Time: {rig['frame_time']:.8f}\n" + "\n".join(rows) + "\n"


def write_rigs(folder: Path) -> List[Path]:
    """Each rig of :data:`RIGS` written as ``folder/NAME``; returns the paths."""
    out = []
    for name in RIGS:
        p = Path(folder) / name
        p.write_text(motion_text(name))
        out.append(p)
    return out
