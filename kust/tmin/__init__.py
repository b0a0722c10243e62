"""Minimum-thrust Earth-Moon transfers (second seed): equinoctial elements with the auxiliary longitude K, perturbations, complex-dual derivatives, the Tmin boundary-value problems."""
