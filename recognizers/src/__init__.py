"""Xu et al. (2012): contour Fourier + BoF-SIFT joint feature, sparse-representation classification.

Modules: ``fourier`` (eqs. 5-6), ``bof`` (SIFT bag of features), ``features``
(segmentation of a sample and the joint vector v = [c_p, s_q]), ``sparse``
(the l1 code of eq. 9 and the class-residual rule of eq. 10), ``ksvd``
(per-class dictionary reduction), ``classifiers`` (SRC and the Table I
baselines), ``methods`` (the registered method names).
"""
