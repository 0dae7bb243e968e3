<nodes>
    <node id="C" x="0" y="0" type="right_before_left"/>
    <node id="N_entry" x="0" y="257.2"/>
    <node id="N_exit" x="0" y="157.2"/>
    <node id="E_entry" x="257.2" y="0"/>
    <node id="E_exit" x="157.2" y="0"/>
    <node id="S_entry" x="0" y="-257.2"/>
    <node id="S_exit" x="0" y="-157.2"/>
    <node id="W_entry" x="-257.2" y="0"/>
    <node id="W_exit" x="-157.2" y="0"/>
</nodes>
