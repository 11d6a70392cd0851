<?xml version="1.0"?>
<!--
  9.4 x 4.5 in two-blade propeller (9450-class) for the lawn-hil F450.
  C_T(J) = 0.105 (1 - (J/0.72)^1.4), C_P(J) = 0.043 (1 - 0.55 (J/0.80)^2.2): static coefficients typical of
  slow-flyer props of this pitch/diameter ratio, thrust vanishing near J = 0.72.
-->
<propeller name="f450 9450 prop" version="1.1">
  <ixx unit="KG*M2">6.0e-05</ixx>
  <diameter unit="IN">9.4</diameter>
  <numblades>2</numblades>
  <constspeed>0</constspeed>
  <table name="C_THRUST" type="internal">
    <tableData>
      0.00  0.1050
      0.05  0.1025
      0.10  0.0984
      0.15  0.0933
      0.20  0.0875
      0.25  0.0811
      0.30  0.0742
      0.35  0.0668
      0.40  0.0589
      0.45  0.0506
      0.50  0.0420
      0.55  0.0330
      0.60  0.0237
      0.65  0.0140
      0.70  0.0041
      0.75  -0.0062
    </tableData>
  </table>
  <table name="C_POWER" type="internal">
    <tableData>
      0.00  0.0430
      0.05  0.0429
      0.10  0.0428
      0.15  0.0424
      0.20  0.0419
      0.25  0.0412
      0.30  0.0403
      0.35  0.0392
      0.40  0.0379
      0.45  0.0363
      0.50  0.0346
      0.55  0.0326
      0.60  0.0304
      0.65  0.0280
      0.70  0.0254
      0.75  0.0225
    </tableData>
  </table>
</propeller>
