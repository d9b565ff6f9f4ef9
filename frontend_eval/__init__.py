"""frontend-eval: a dense monocular SLAM front-end with a learned outlier-mask prior, and its evaluation.

Zhang & Leonard, "A Front-End for Dense Monocular SLAM using a Learned Outlier Mask Prior", ICRA 2021.
"""

__version__ = "0.1.0"
