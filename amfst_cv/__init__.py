"""amfst_cv: real-time sparse tissue point tracking under instrument occlusion.

An OpenCV-centric, CPU-first implementation of A-MFST (Chen, Wu, Schmidt,
Salcudean: "A-MFST: Adaptive Multi-Flow Sparse Tracker for Real-Time Tissue
Tracking Under Occlusion"), an unsupervised, sparse variant of the Multi-Flow
Tracker MFT (Neoral, Šerých, Matas, WACV 2024).

Stages, one sub-package each: :mod:`amfst_cv.flow`, :mod:`amfst_cv.stereo`,
:mod:`amfst_cv.segmentation`, :mod:`amfst_cv.tracking`,
:mod:`amfst_cv.evaluation`, :mod:`amfst_cv.io`, plus the synthetic
ground-truth generator :mod:`amfst_cv.synth` and the command line
:mod:`amfst_cv.cli`.
"""
import logging

__version__ = "0.1.0"

logging.getLogger(__name__).addHandler(logging.NullHandler())
